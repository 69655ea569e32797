apiVersion: v1
kind: Service
metadata:
  name: holeplan-http
  labels:
    app.kubernetes.io/name: holeplan
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: holeplan
  ports:
    - name: http
      port: 8080
      targetPort: http
