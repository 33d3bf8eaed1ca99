apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: iamri
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/component: server
