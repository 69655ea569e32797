# docker compose -f deploy/compose.yaml up   (or podman-compose)
services:
  holeplan:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      target: runtime
    image: holeplan:latest
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:8080:8080"
    environment:
      HOLEPLAN_GRPC_ADDR: "0.0.0.0:50051"
      HOLEPLAN_HTTP_ADDR: "0.0.0.0:8080"
      HOLEPLAN_LOG_FORMAT: "json"
      HOLEPLAN_QUEUE_CAPACITY: "16"
      HOLEPLAN_DRAIN_TIMEOUT_S: "20"
      RUST_LOG: "info"
    healthcheck:
      test: ["CMD", "/usr/local/bin/holeplan", "probe", "--url", "http://127.0.0.1:8080/healthz"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 5s
    stop_signal: SIGTERM
    stop_grace_period: 30s
    restart: unless-stopped
