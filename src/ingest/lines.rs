//! The lines of an NDJSON stream: tokio-util's `LinesCodec` (the newline search, the
//! length limit with the rest of a long line skipped, UTF-8) over one connection's reads.
//! Its two refusals come back as lines, so a long or non-UTF-8 line is answered and the
//! connection read on.

use tokio::io::{AsyncRead, AsyncReadExt};
use tokio_util::bytes::BytesMut;
use tokio_util::codec::{Decoder, LinesCodec, LinesCodecError};
use tokio_util::sync::CancellationToken;

/// How much is read from the socket at once.
const READ_BYTES: usize = 256 * 1024;

/// One line of the stream, without its newline (nor a `\r` before it).
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Line {
    Text(String),
    /// Longer than the limit: its bytes were skipped, not kept.
    TooLong,
    NotUtf8,
}

/// A connection's reading half, cut into lines.
pub(crate) struct Lines<R> {
    read: R,
    buffer: BytesMut,
    codec: LinesCodec,
}

impl<R: AsyncRead + Unpin> Lines<R> {
    pub(crate) fn new(read: R, max_line_bytes: usize) -> Lines<R> {
        Lines {
            read,
            buffer: BytesMut::with_capacity(READ_BYTES),
            codec: LinesCodec::new_with_max_length(max_line_bytes),
        }
    }

    /// Whether another complete line is already here, taken without a read.
    pub(crate) fn more_buffered(&self) -> bool {
        self.buffer.contains(&b'\n')
    }

    /// The next line; `None` at the end of the stream or on shutdown, an error after
    /// `idle` without a byte. Only a read waits, and only a read watches for shutdown:
    /// lines already here are taken without touching the cancellation token.
    pub(crate) async fn next(
        &mut self,
        shutdown: &CancellationToken,
        idle: std::time::Duration,
    ) -> std::io::Result<Option<Line>> {
        loop {
            if let Some(line) = lift(self.codec.decode(&mut self.buffer))? {
                return Ok(Some(line));
            }
            self.buffer.reserve(READ_BYTES);
            let read = tokio::select! {
                _ = shutdown.cancelled() => return Ok(None),
                _ = tokio::time::sleep(idle) => {
                    return Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "idle connection"));
                }
                read = self.read.read_buf(&mut self.buffer) => read?,
            };
            if read == 0 {
                // The last line may lack its newline.
                return lift(self.codec.decode_eof(&mut self.buffer));
            }
        }
    }
}

/// The codec's answer as a line: its length and UTF-8 refusals are lines too.
fn lift(decoded: Result<Option<String>, LinesCodecError>) -> std::io::Result<Option<Line>> {
    match decoded {
        Ok(line) => Ok(line.map(Line::Text)),
        Err(LinesCodecError::MaxLineLengthExceeded) => Ok(Some(Line::TooLong)),
        Err(LinesCodecError::Io(e)) if e.kind() == std::io::ErrorKind::InvalidData => {
            Ok(Some(Line::NotUtf8))
        }
        Err(LinesCodecError::Io(e)) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn all(input: &[u8], max: usize) -> Vec<Line> {
        let mut lines = Lines::new(input, max);
        let (stop, idle) = (CancellationToken::new(), std::time::Duration::from_secs(5));
        let mut out = Vec::new();
        while let Some(line) = lines.next(&stop, idle).await.unwrap() {
            out.push(line);
        }
        out
    }

    fn text(s: &str) -> Line {
        Line::Text(s.to_string())
    }

    #[tokio::test]
    async fn long_and_invalid_lines_are_lines_and_reading_goes_on() {
        let input = b"{\"a\":1}\r\n0123456789abc\n\xff\xfe\n\nlast";
        assert_eq!(
            all(input, 10).await,
            vec![
                text("{\"a\":1}"),
                Line::TooLong,
                Line::NotUtf8,
                text(""),
                text("last")
            ]
        );
    }

    #[tokio::test]
    async fn a_line_at_the_limit_is_kept_and_one_over_it_is_not() {
        assert_eq!(
            all(b"0123456789\n0123456789a\nok\n", 10).await,
            vec![text("0123456789"), Line::TooLong, text("ok")]
        );
    }

    #[tokio::test]
    async fn a_long_last_line_without_newline_is_too_long() {
        assert_eq!(
            all(b"ok\n0123456789abcdef", 10).await,
            vec![text("ok"), Line::TooLong]
        );
    }

    #[tokio::test]
    async fn buffered_lines_are_taken_after_shutdown_but_no_read_is_made() {
        let (mut client, server) = tokio::io::duplex(1024);
        tokio::io::AsyncWriteExt::write_all(&mut client, b"one\ntwo\n")
            .await
            .unwrap();
        let mut lines = Lines::new(server, 100);
        let (stop, idle) = (CancellationToken::new(), std::time::Duration::from_secs(5));
        assert_eq!(lines.next(&stop, idle).await.unwrap(), Some(text("one")));
        assert!(lines.more_buffered());
        stop.cancel();
        assert_eq!(lines.next(&stop, idle).await.unwrap(), Some(text("two")));
        assert!(!lines.more_buffered());
        assert_eq!(lines.next(&stop, idle).await.unwrap(), None);
    }
}
