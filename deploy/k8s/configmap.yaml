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
  HOLEPLAN_QUEUE_CAPACITY: "16"
  HOLEPLAN_DRAIN_TIMEOUT_S: "20"
  RUST_LOG: "info"
