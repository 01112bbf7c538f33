# The service plus a simulated five-radar network streaming into it.
#   docker compose -f deploy/compose.yaml up --build
# Dashboard: http://localhost:8080/
services:
  gridlock:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    ports:
      - "127.0.0.1:8080:8080"
      - "127.0.0.1:7001:7001"
      - "127.0.0.1:8600:8600/udp"
    volumes:
      - gridlock-data:/var/lib/gridlock
    environment:
      GRIDLOCK_REGISTRATION__INTERVAL_S: "10"
      # Example tokens only: set your own (docs/SECURITY.md).
      GRIDLOCK_TOKEN_FEED: "compose-feed-token-change-me"
      GRIDLOCK_TOKEN_OPERATOR: "compose-operator-token-change-me"
    restart: unless-stopped

  simulator:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    depends_on:
      - gridlock
    # Replays the five-radar scenario 1000 times at 20 plots/s (about real time).
    command: ["simulate", "--scenario", "/etc/gridlock/scenarios/five-radar.toml",
              "--to", "tcp://gridlock:7001", "--rate", "20", "--repeat", "1000",
              "--token", "compose-feed-token-change-me"]
    restart: on-failure

volumes:
  gridlock-data:
