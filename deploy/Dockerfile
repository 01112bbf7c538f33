# Multi-stage build: compile in the Rust image, run in a slim Debian with only the binary.
#   docker build -f deploy/Dockerfile -t gridlock .
#   docker run -p 8080:8080 -p 7001:7001 -v gridlock-data:/var/lib/gridlock gridlock
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
# The build's target CPU (x86-64-v3): see .cargo/config.toml.
COPY .cargo .cargo
COPY src src
COPY migrations migrations
COPY config config
COPY benches benches
COPY examples examples
RUN cargo build --release --locked --bin gridlock && strip target/release/gridlock

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /var/lib/gridlock gridlock \
    && mkdir -p /var/lib/gridlock /etc/gridlock && chown gridlock /var/lib/gridlock
COPY --from=build /src/target/release/gridlock /usr/local/bin/gridlock
COPY deploy/gridlock.toml /etc/gridlock/gridlock.toml
COPY config/scenarios /etc/gridlock/scenarios
USER gridlock
WORKDIR /var/lib/gridlock
ENV GRIDLOCK_SERVER__DATABASE=sqlite:///var/lib/gridlock/gridlock.db \
    GRIDLOCK_SERVER__HTTP=0.0.0.0:8080 \
    GRIDLOCK_SERVER__TCP=0.0.0.0:7001
VOLUME ["/var/lib/gridlock"]
EXPOSE 8080 7001 8600/udp
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s CMD ["/usr/local/bin/gridlock", "--version"]
ENTRYPOINT ["/usr/local/bin/gridlock"]
CMD ["serve", "--config", "/etc/gridlock/gridlock.toml"]
