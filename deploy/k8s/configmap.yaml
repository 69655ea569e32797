apiVersion: v1
kind: ConfigMap
metadata:
  name: holeplan-config
  labels:
    app.kubernetes.io/name: holeplan
data:
  HOLEPLAN_GRPC_ADDR: "0.0.0.0:50051"
  HOLEPLAN_HTTP_ADDR: "0.0.0.0:8080"
  HOLEPLAN_LOG_FORMAT: "json"
  HOLEPLAN_WORKERS: "2"
  # Sized so that the worst case stays under the pod's 512Mi limit (README, "Memory per
  # request"): bodies in receipt 64 MiB, 4 queued jobs x a 16 MiB message, 2 running jobs x
  # (16 MiB message + 16 MiB decoded + 52 bytes x 1M points), 256 connections' buffers, and
  # about 60 MB of process: about 400 MB.
  HOLEPLAN_QUEUE_CAPACITY: "4"
  HOLEPLAN_MAX_MESSAGE_BYTES: "16777216"
  HOLEPLAN_MAX_DECODED_BYTES: "16777216"
  HOLEPLAN_MAX_INFLIGHT_BODY_BYTES: "67108864"
  HOLEPLAN_MAX_POINTS: "1000000"
  HOLEPLAN_MAX_CONNECTIONS: "256"
  HOLEPLAN_DRAIN_TIMEOUT_S: "20"
  RUST_LOG: "info"
