# Two gridlock instances sharing one PostgreSQL: one leads (runs and stores the
# registrations), the other follows (same corrected tracks, same /api/v1/biases) and
# takes over within about 2.5 s if the leader goes (docs/OPERATIONS.md, "Redundant
# deployment"). Each instance is fed by a simulator of its own, as stations that send
# to both would.
#   docker compose -f deploy/redundant/compose.yaml up --build
# Dashboards: http://localhost:8080/ (a) and http://localhost:8081/ (b).
# Failover: docker compose -f deploy/redundant/compose.yaml kill gridlock-a
x-gridlock: &gridlock
  build:
    context: ../..
    dockerfile: deploy/Dockerfile
  depends_on:
    postgres:
      condition: service_healthy
  restart: unless-stopped

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: gridlock
      # Example only: set your own, or use a secrets file.
      POSTGRES_PASSWORD: compose-db-password-change-me
      POSTGRES_DB: gridlock
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "gridlock", "-d", "gridlock"]
      interval: 2s
      timeout: 2s
      retries: 30
    restart: unless-stopped

  gridlock-a:
    <<: *gridlock
    ports: ["127.0.0.1:8080:8080"]
    environment: &env
      GRIDLOCK_SERVER__DATABASE: "postgres://gridlock:compose-db-password-change-me@postgres:5432/gridlock"
      GRIDLOCK_CLUSTER__INSTANCE: "a"
      GRIDLOCK_REGISTRATION__INTERVAL_S: "10"
      GRIDLOCK_TOKEN_FEED: "compose-feed-token-change-me"
      GRIDLOCK_TOKEN_OPERATOR: "compose-operator-token-change-me"

  gridlock-b:
    <<: *gridlock
    ports: ["127.0.0.1:8081:8080"]
    environment:
      <<: *env
      GRIDLOCK_CLUSTER__INSTANCE: "b"

  feed-a:
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    depends_on: [gridlock-a]
    command: ["simulate", "--scenario", "/etc/gridlock/scenarios/five-radar.toml",
              "--to", "tcp://gridlock-a:7001", "--rate", "20", "--repeat", "1000",
              "--token", "compose-feed-token-change-me"]
    restart: on-failure

  feed-b:
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    depends_on: [gridlock-b]
    command: ["simulate", "--scenario", "/etc/gridlock/scenarios/five-radar.toml",
              "--to", "tcp://gridlock-b:7001", "--rate", "20", "--repeat", "1000",
              "--token", "compose-feed-token-change-me"]
    restart: on-failure

volumes:
  postgres-data:
