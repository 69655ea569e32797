# Headless: DNS returns every ready pod, so gRPC clients balance per call (round_robin) over
# long-lived HTTP/2 connections; a ClusterIP would pin each connection to one pod.
apiVersion: v1
kind: Service
metadata:
  name: holeplan-grpc
  labels:
    app.kubernetes.io/name: holeplan
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: holeplan
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
