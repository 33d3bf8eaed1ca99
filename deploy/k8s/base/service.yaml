# One address for all replicas (kube-proxy balances connections).
apiVersion: v1
kind: Service
metadata:
  name: iamri
spec:
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
