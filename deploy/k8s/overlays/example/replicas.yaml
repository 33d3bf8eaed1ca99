apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: iamri
spec:
  minReplicas: 3
  maxReplicas: 12
