# Every replica's own address in DNS, for client-side balancing of calls (not only of
# connections): iamri --server iamri-headless.NAMESPACE.svc.cluster.local:50051 resolves them
# all and balances round-robin.
apiVersion: v1
kind: Service
metadata:
  name: iamri-headless
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
