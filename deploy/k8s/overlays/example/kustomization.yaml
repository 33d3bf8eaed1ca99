# An example deployment: namespace robots, the image from a registry, more replicas, the real
# database URI. kubectl apply -k deploy/k8s/overlays/example
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: robots
resources:
  - ../../base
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
  # The TLS keys stay those of the base until the cluster's certificate manager writes them.
  - name: iamri-secrets
    behavior: merge
    literals:
      - store-uri=postgresql://iamri:example-password@postgres.databases.svc.cluster.local:5432/iamri
patches:
  - path: replicas.yaml
