apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: holeplan
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: holeplan
