//! The TCP plot stream: NDJSON, one plot per line. A bad line (or one over
//! `server.tcp_max_line_bytes`, 64 KiB by default) gets
//! one error line back, `{"error": "...", "line": n}`, and the connection stays open.
//! When tokens are configured the first line is the handshake `{"token": "…"}`: a
//! missing or unknown token gets an error line and the connection is closed; after it,
//! a plot for a radar the token is not bound to gets an error line.
//! A connection that has not authenticated within `server.header_timeout_s` is closed,
//! blank lines or not; one whose error replies are not read within
//! `server.tcp_write_timeout_s` is closed too.
//! Valid lines are handed to the ingest queue in batches; when the queue is full the
//! connection simply stops being read (TCP backpressure), so nothing accepted is dropped.

use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;

use super::lines::{Line, Lines};
use super::parse::wall_now_s;
use super::sink::{Batch, Live, Sink};
use crate::domain::{Plot, RadarIdx};
use crate::infra::limits::{CapReached, ConnectionLimit, Slot, accept_loop};

/// Largest batch handed over at once.
const MAX_BATCH: usize = 4096;

/// Serves NDJSON streams until shutdown, within `limit`; with `tls`, each connection
/// starts with a TLS handshake (bounded by the idle timeout).
pub async fn serve(
    listener: TcpListener,
    sink: Sink,
    limit: ConnectionLimit,
    tls: Option<TlsAcceptor>,
    shutdown: CancellationToken,
) {
    let refusal: fn(CapReached) -> String = |r| {
        format!(
            "{}\n",
            serde_json::json!({ "error": r.reason(), "line": 0 })
        )
    };
    let token = shutdown.clone();
    let tokens = sink.clone();
    accept_loop(
        listener,
        limit,
        "tcp",
        Some(refusal),
        move || tokens.config().auth.enabled(),
        shutdown,
        move |stream, peer, mut slot| {
            let (sink, token, tls) = (sink.clone(), token.clone(), tls.clone());
            async move {
                let idle =
                    std::time::Duration::from_secs_f64(sink.config().server.tcp_idle_timeout_s);
                let ended = match tls {
                    None => connection(stream, &sink, &mut slot, token).await,
                    Some(acceptor) => {
                        match crate::infra::tls::accept(&acceptor, stream, idle).await {
                            Ok(tls) => connection(tls, &sink, &mut slot, token).await,
                            Err(e) => Err(e),
                        }
                    }
                };
                if let Err(e) = ended {
                    tracing::debug!(%peer, error = %e, "tcp connection ended");
                }
            }
        },
    )
    .await;
}

async fn connection<S>(
    stream: S,
    sink: &Sink,
    slot: &mut Slot,
    shutdown: CancellationToken,
) -> std::io::Result<()>
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let (read, mut write) = tokio::io::split(stream);
    let mut batch = Vec::new();
    let mut line_no = 0u64;
    let server = sink.config().server.clone();
    let idle = std::time::Duration::from_secs_f64(server.tcp_idle_timeout_s);
    let write_timeout = std::time::Duration::from_secs_f64(server.tcp_write_timeout_s);
    let max_line = server.tcp_max_line_bytes;
    let mut lines = Lines::new(read, max_line);
    // An unauthenticated connection has the header timeout to present its token, however
    // many blank lines it sends meanwhile.
    let handshake_by =
        tokio::time::Instant::now() + std::time::Duration::from_secs_f64(server.header_timeout_s);
    let mut ended = Ok(());
    let mut principal: Option<crate::infra::auth::Principal> = None;
    let auth = sink.config().auth.enabled();
    // Refreshed at every hand-over, so a reload reaches open connections.
    let mut live = sink.live();
    let mut wall_s = wall_now_s();
    loop {
        let next = lines.next(&shutdown, idle);
        let next = if auth && principal.is_none() {
            tokio::select! {
                r = tokio::time::timeout_at(handshake_by, next) => match r {
                    Ok(r) => r,
                    Err(_) => {
                        sink.refuse(None, "unauthenticated");
                        ended = Err(std::io::Error::new(
                            std::io::ErrorKind::TimedOut,
                            "no handshake within the header timeout",
                        ));
                        break;
                    }
                },
                // A newer unauthenticated connection needed the room.
                () = slot.evicted() => {
                    sink.refuse(None, "unauthenticated_evicted");
                    break;
                }
            }
        } else {
            next.await
        };
        let line = match next {
            Ok(Some(line)) => line,
            Ok(None) => break,
            Err(e) => {
                ended = Err(e);
                break;
            }
        };
        line_no += 1;
        // The clock the plots are held against, read once per batch.
        if batch.is_empty() {
            wall_s = wall_now_s();
        }
        if auth && principal.is_none() {
            match before_handshake(sink, slot, &line) {
                Handshake::Blank => continue,
                Handshake::Accepted(p) => {
                    principal = Some(p);
                    continue;
                }
                Handshake::Refused(refusal) => {
                    let reply = serde_json::json!({ "error": refusal, "line": line_no });
                    let _ = reply_line(&mut write, &reply, write_timeout).await;
                    break;
                }
            }
        }
        let may_send = |radar| !auth || principal.as_ref().is_some_and(|a| a.may_send_for(radar));
        let error = match &line {
            Line::Text(text) => take_plot(sink, &live, text, wall_s, may_send, &mut batch),
            Line::TooLong => {
                sink.refuse(None, "line_too_long");
                Some((format!("line longer than {max_line} bytes"), None))
            }
            Line::NotUtf8 => {
                sink.refuse(None, "not_utf8");
                Some(("line is not UTF-8".to_string(), None))
            }
        };
        if let Some((message, field)) = error {
            let mut reply = serde_json::json!({ "error": message, "line": line_no });
            if let Some(field) = field {
                reply["field"] = field.into();
            }
            if let Err(e) = reply_line(&mut write, &reply, write_timeout).await {
                if e.kind() == std::io::ErrorKind::TimedOut {
                    // What the client sent after this line is not read: say so.
                    sink.refuse(None, "replies_not_read");
                }
                ended = Err(e);
                break;
            }
        }
        // Hand over when no further complete line is already buffered, or when large.
        let more_buffered = lines.more_buffered();
        if !batch.is_empty() && (!more_buffered || batch.len() >= MAX_BATCH) {
            if !sink.submit(Batch::Plots(std::mem::take(&mut batch))).await {
                break;
            }
            live = sink.live();
        }
    }
    // Whatever was accepted is handed over, however the connection ended.
    if !batch.is_empty() {
        sink.submit(Batch::Plots(batch)).await;
    }
    ended
}

/// What a line before the handshake does.
enum Handshake {
    /// A blank line, waited through.
    Blank,
    Accepted(crate::infra::auth::Principal),
    /// Answered with this and the connection closed.
    Refused(String),
}

/// Before the handshake only blank lines are waited through: any other line that is not
/// a valid handshake (junk, not UTF-8, too long) is refused, and so is a valid one when
/// the authenticated connections are at their cap.
fn before_handshake(sink: &Sink, slot: &mut Slot, line: &Line) -> Handshake {
    let text = match line {
        Line::Text(text) => Some(text.as_str()),
        Line::TooLong | Line::NotUtf8 => None,
    };
    if text.is_some_and(|t| t.trim().is_empty()) {
        return Handshake::Blank;
    }
    match text.and_then(|t| handshake(sink, t)) {
        Some(p) => match slot.authenticate() {
            Ok(()) => Handshake::Accepted(p),
            Err(cap) => {
                sink.refuse(None, "connection_cap");
                Handshake::Refused(cap.reason().to_string())
            }
        },
        None => {
            sink.refuse(None, "unauthenticated");
            Handshake::Refused(
                "authentication required: the first line must be {\"token\": \"...\"} with a station token".to_string(),
            )
        }
    }
}

/// A line's plot into `batch`; or why it was refused (message, field), counted.
fn take_plot(
    sink: &Sink,
    live: &Live,
    text: &str,
    wall_s: f64,
    may_send: impl Fn(RadarIdx) -> bool,
    batch: &mut Vec<Plot>,
) -> Option<(String, Option<String>)> {
    if text.trim().is_empty() {
        return None;
    }
    match live.parser.plot_live(text, wall_s) {
        Ok(p) if !may_send(p.radar) => {
            sink.refuse(Some(p.radar), "forbidden");
            Some((
                format!(
                    "this token may not send for radar {}",
                    live.config.network.radar(p.radar).id
                ),
                None,
            ))
        }
        Ok(p) => {
            batch.push(p);
            None
        }
        Err(e) => {
            sink.refuse(e.radar, e.reason());
            Some((e.message, e.field))
        }
    }
}

/// Writes one error line; a client that does not read its replies within `deadline` is
/// dropped (it would otherwise hold its slot, and its address's, for ever).
async fn reply_line<W: tokio::io::AsyncWrite + Unpin>(
    write: &mut W,
    reply: &serde_json::Value,
    deadline: std::time::Duration,
) -> std::io::Result<()> {
    match tokio::time::timeout(deadline, write.write_all(format!("{reply}\n").as_bytes())).await {
        Ok(r) => r,
        Err(_) => Err(std::io::Error::new(
            std::io::ErrorKind::TimedOut,
            "the client does not read its replies",
        )),
    }
}

/// The principal of a `{"token": "…"}` line.
fn handshake(sink: &Sink, text: &str) -> Option<crate::infra::auth::Principal> {
    #[derive(serde::Deserialize)]
    struct Hello<'a> {
        #[serde(borrow)]
        token: std::borrow::Cow<'a, str>,
    }
    let hello: Hello = serde_json::from_str(text).ok()?;
    sink.config().auth.identify(&hello.token)
}
