# An example deployment: namespace robots, the image from a registry, more replicas, the real
# database URI, and TLS with the certificate of Secret iamri-tls (type kubernetes.io/tls), which
# the cluster's certificate manager writes (for cert-manager: a Certificate with
# secretName: iamri-tls). kubectl apply -k deploy/k8s/overlays/example
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: robots
resources:
  - ../../base
components:
  - ../../components/tls
images:
  - name: iamri
    newName: registry.example.com/iamri
    newTag: 0.1.0
configMapGenerator:
  - name: iamri-flags
    behavior: merge
    literals:
      - IAMRI_LOG_LEVEL=info
      - IAMRI_RESYNC_INTERVAL=30s
secretGenerator:
  - name: iamri-secrets
    behavior: merge
    literals:
      - store-uri=postgresql://iamri:example-password@postgres.databases.svc.cluster.local:5432/iamri
patches:
  - path: replicas.yaml
