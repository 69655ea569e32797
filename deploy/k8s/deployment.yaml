apiVersion: apps/v1
kind: Deployment
metadata:
  name: holeplan
  labels:
    app.kubernetes.io/name: holeplan
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: holeplan
  template:
    metadata:
      labels:
        app.kubernetes.io/name: holeplan
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: "/metrics"
    spec:
      # Longer than the drain timeout (20 s) plus the preStop delay (5 s).
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: holeplan
          image: holeplan:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          envFrom:
            - configMapRef:
                name: holeplan-config
          ports:
            - name: grpc
              containerPort: 50051
            - name: http
              containerPort: 8080
          resources:
            # Measured (README, `holeplan bench service`): two workers saturate two cores; peak
            # RSS 47 MB under 8 clients of 640x480 depth images. A full queue of 1280x960 clouds
            # (16 x 14.7 MB) fits in the limit.
            requests:
              cpu: "1"
              memory: 128Mi
            limits:
              cpu: "2"
              memory: 512Mi
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 1
            failureThreshold: 30
          lifecycle:
            # Let endpoints and client-side balancers drop this pod before SIGTERM.
            preStop:
              sleep:
                seconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
