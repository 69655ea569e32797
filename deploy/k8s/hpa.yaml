apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: holeplan
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: holeplan
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
